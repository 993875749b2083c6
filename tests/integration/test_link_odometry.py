"""Flying on ODOMETRY (issue 14 item 6, round 4), real MAVSDK (the app's VehicleLink) on
loopback: against the sim sending ODOMETRY as PX4 >= v1.14 does the link switches (ODOMETRY at
the loop rate, the other two at FALLBACK_HZ, one callback a sample); as PX4 <= v1.13 (body
velocity) too; a sim whose ODOMETRY has no heading reference, sends none, or has no such
stream, and a pymavlink vehicle that never sends it, leave the link on LOCAL_POSITION_NED +
ATTITUDE_QUATERNION at the loop rate with one warning line. A short hover flown both ways.
Every process and thread started here ends."""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from test_fly_support import write_mission  # noqa: E402

from uam_offboard.app.runner import FlightRunner, FlyOptions  # noqa: E402
from uam_offboard.link import VehicleLink  # noqa: E402
from uam_offboard.link.streams import ATTITUDE_EULER_HZ, FALLBACK_HZ  # noqa: E402
from uam_offboard.mission import load_mission  # noqa: E402
from uam_offboard.model.params import UamParams  # noqa: E402
from uam_offboard.records import Phase, read_flight_log  # noqa: E402
from uam_offboard.sim.launch import free_udp_port, run_sim_process  # noqa: E402

pytestmark = pytest.mark.integration

RATE_HZ = 200.0


def _counting(link: VehicleLink) -> dict[str, int]:
    calls: dict[str, int] = {}
    c = link.cache
    for name in [n for n in dir(c) if n.startswith("on_")]:
        fn = getattr(c, name)

        def cb(*a, _fn=fn, _n=name[3:]):
            calls[_n] = calls.get(_n, 0) + 1
            return _fn(*a)
        setattr(c, name, cb)
    return calls


async def _listen(port: int, via: str = "struct", seconds: float = 2.0):
    link = VehicleLink(f"udpin://127.0.0.1:{port}", odometry=via)
    calls = _counting(link)
    try:
        await link.connect(10.0)
        warnings = await link.set_rates(RATE_HZ)
        await asyncio.sleep(0.5)
        calls.clear()
        t0 = time.monotonic()
        pairs = []
        for _ in range(20):                 # the snapshot against the latest fallback sample
            await asyncio.sleep(seconds / 20)
            s = link.cache.snapshot()
            pv = link.cache._posvel
            pairs.append((s.pos_ned_m.copy(), np.array(pv[1][0:3]), s.state_age_s,
                          s.posvel_seq))
        wall = time.monotonic() - t0
        rate = {k: v / wall for k, v in calls.items()}
        return (warnings, dict(link.stream_results), rate, link.cache.state_source,
                link.odometry_verdict, link.odometry_path, pairs, link.cache.bad_messages)
    finally:
        await link.close()


def _settings(tmp_path, mode: str) -> list[str]:
    p = tmp_path / f"odometry-{mode}.yaml"
    p.write_text(f"odometry: {mode}\n")
    return ["--config", str(p)]


@pytest.mark.parametrize("via", ["struct", "telemetry", "direct"])
def test_on_px4s_odometry_the_link_flies_on_it_one_callback_a_sample(via):
    port = free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=free_udp_port()):
        (warnings, results, rate, source, verdict, path, pairs,
         bad) = asyncio.run(_listen(port, via))
    assert warnings == [] and bad == 0
    assert results == {"ODOMETRY": "accepted", "LOCAL_POSITION_NED": "accepted",
                       "ATTITUDE_QUATERNION": "accepted", "ATTITUDE": "accepted"}
    assert source == "ODOMETRY" and path == via
    assert verdict.usable and verdict.velocity_ned
    assert verdict.why == "pose MAV_FRAME_LOCAL_NED, velocity MAV_FRAME_LOCAL_NED"
    # (the host's load: generous bands; the rates are far apart)
    assert 150 < rate["odometry" if via != "direct" else "odometry_direct"] < 230
    assert abs(rate["position_velocity_ned"] - FALLBACK_HZ) < 4
    assert abs(rate["attitude_quaternion"] - FALLBACK_HZ) < 4
    assert abs(rate["angular_velocity_body"] - FALLBACK_HZ - ATTITUDE_EULER_HZ) < 5
    # the state is ODOMETRY's: fresh at its rate, the same estimate as the fallback's
    ages = [p[2] for p in pairs]
    assert np.median(ages) < 0.02
    assert max(float(np.linalg.norm(a - b)) for a, b, _, _ in pairs) < 0.05
    seqs = [p[3] for p in pairs]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))


def test_px4_1_13s_body_frame_velocity_is_taken_and_rotated(tmp_path):
    port = free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=free_udp_port(),
                         args=_settings(tmp_path, "px4-1.13")):
        warnings, results, rate, source, verdict, *_ = asyncio.run(_listen(port))
    assert warnings == [] and source == "ODOMETRY"
    assert verdict.usable and not verdict.velocity_ned
    assert verdict.why == "pose MAV_FRAME_LOCAL_NED, velocity MAV_FRAME_BODY_FRD"


@pytest.mark.parametrize("mode, why", [
    ("local-frd", "pose in MAV_FRAME_LOCAL_FRD: no heading reference"),
    ("silent", "none arrived within 2 s"),
    ("absent", "DENIED"),
])
def test_odometry_it_cannot_use_leaves_the_two_messages_at_the_loop_rate(tmp_path, mode, why):
    port = free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=free_udp_port(),
                         args=_settings(tmp_path, mode)):
        warnings, results, rate, source, verdict, path, pairs, _ = asyncio.run(_listen(port))
    assert warnings == [f"telemetry: ODOMETRY at {RATE_HZ:g} Hz not used ({why}); flying on "
                        f"LOCAL_POSITION_NED + ATTITUDE_QUATERNION at {RATE_HZ:g} Hz"]
    assert results["ODOMETRY"] == (why if mode == "absent" else f"not used: {why}")
    assert source == "LOCAL_POSITION_NED+ATTITUDE_QUATERNION" and path == ""
    assert 150 < rate["position_velocity_ned"] < 230
    assert 150 < rate["attitude_quaternion"] < 230
    assert "odometry" not in rate and "odometry_direct" not in rate
    assert np.median([p[2] for p in pairs]) < 0.02


class NoOdometryVehicle(threading.Thread):
    """A PX4-looking pymavlink vehicle that accepts every SET_MESSAGE_INTERVAL but streams
    only HEARTBEAT, LOCAL_POSITION_NED and ATTITUDE_QUATERNION (50 Hz): no ODOMETRY."""

    def __init__(self, client_port: int):
        super().__init__(daemon=True, name="no-odometry-vehicle")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.client = ("127.0.0.1", client_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.stop = threading.Event()
        self.asked: dict[int, float] = {}

    def _send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.client)
        self.mav.seq = (self.mav.seq + 1) & 0xFF

    def run(self) -> None:
        decoder = mavlink.MAVLink(None)
        next_hb = next_tel = 0.0
        t0 = time.monotonic()
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb = now + 0.5
                    self._send(mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0,
                        mavlink.MAV_STATE_STANDBY, 3))
                if now >= next_tel:
                    next_tel = now + 0.02
                    ms = int((now - t0) * 1e3)
                    self._send(mavlink.MAVLink_local_position_ned_message(
                        ms, 0.1, 0.2, -0.3, 0.0, 0.0, 0.0))
                    self._send(mavlink.MAVLink_attitude_quaternion_message(
                        ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4))
                try:
                    data, _ = self.sock.recvfrom(65535)
                except (TimeoutError, OSError):
                    continue
                try:
                    msgs = decoder.parse_buffer(data) or []
                except mavlink.MAVError:
                    continue
                for m in msgs:
                    self.on_message(m)
        finally:
            self.sock.close()

    def on_message(self, m) -> None:
        """One message from the app: every command accepted (SET_MESSAGE_INTERVAL noted)."""
        if m.get_type() == "COMMAND_LONG":
            if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.asked[int(m.param1)] = m.param2
            self._send(mavlink.MAVLink_command_ack_message(
                m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                m.get_srcComponent()))


def test_a_pymavlink_vehicle_without_odometry_flies_on_the_two_messages():
    port = free_udp_port()
    vehicle = NoOdometryVehicle(port)
    vehicle.start()
    try:
        warnings, results, rate, source, verdict, path, pairs, _ = asyncio.run(
            _listen(port, seconds=1.0))
    finally:
        vehicle.stop.set()
        vehicle.join(5.0)
    assert warnings == ["telemetry: ODOMETRY at 200 Hz not used (none arrived within 2 s); "
                        "flying on LOCAL_POSITION_NED + ATTITUDE_QUATERNION at 200 Hz"]
    assert source == "LOCAL_POSITION_NED+ATTITUDE_QUATERNION"
    # asked at the loop rate, then back to its default (interval 0); the two at the loop rate
    assert vehicle.asked[331] == 0.0
    assert vehicle.asked[32] == pytest.approx(1e6 / RATE_HZ)
    assert vehicle.asked[31] == pytest.approx(1e6 / RATE_HZ)
    assert pairs[-1][0].tolist() == pytest.approx([0.1, 0.2, -0.3])
    assert 30 < rate["position_velocity_ned"] < 70    # the vehicle's own 50 Hz


def _hover(tmp_path, args=()):
    mission = write_mission(tmp_path, "polygon_1m8", "odometry-hover",
                            takeoff={"altitude_m": 1.0, "settle_s": 0.5},
                            segments=[{"type": "hold", "duration_s": 3.0}])
    port, gcs = free_udp_port(), free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=gcs, args=["--wind", "0", *args]):
        runner = FlightRunner(load_mission(mission),
                              FlyOptions(connect=f"udpin://127.0.0.1:{port}",
                                         log_dir=str(tmp_path), quiet=True,
                                         handle_sigint=False),
                              params=UamParams.paper())
        s = asyncio.run(runner.run())
    return runner, s, read_flight_log(runner.flight_log.paths["csv"])


def test_a_hover_flown_on_odometry(tmp_path):
    runner, s, log = _hover(tmp_path)
    assert s["completed"] is True, s["failsafes"]
    assert runner.cache.state_source == "ODOMETRY" and runner.link.odometry_path == "poll"
    assert not [e for e in log.events if e.text.startswith("telemetry:")]
    track = log["phase"] == int(Phase.TRACKING)
    assert track.sum() > 100
    assert np.all(np.isfinite(log["pos_ned_m"][track])) and np.all(
        np.isfinite(log["vel_ned_m_s"][track]))
    # state ages of one sample at the loop rate (pos_age_ms is the ODOMETRY sample's)
    assert np.median(log["pos_age_ms"][track]) < 10.0
    assert max(s["mean_abs_error_m"]) < 0.02


def test_a_hover_without_odometry_flies_as_before_with_one_warning(tmp_path):
    runner, s, log = _hover(tmp_path, _settings(tmp_path, "absent"))
    assert s["completed"] is True, s["failsafes"]
    assert runner.cache.state_source == "LOCAL_POSITION_NED+ATTITUDE_QUATERNION"
    texts = [e.text for e in log.events if e.text.startswith("telemetry:")]
    assert texts == ["telemetry: ODOMETRY at 100 Hz not used (DENIED); flying on "
                     "LOCAL_POSITION_NED + ATTITUDE_QUATERNION at 100 Hz"]
    assert max(s["mean_abs_error_m"]) < 0.02


async def _listen_poll(port: int, seconds: float = 2.0):
    """The link on its default path (ODOMETRY polled at the snapshot), and beside it a ctypes
    struct subscription of the same messages recording (time_usec -> the 13 numbers)."""
    from uam_offboard.link.odometry import subscribe_odometry_struct

    link = VehicleLink(f"udpin://127.0.0.1:{port}")
    calls = _counting(link)
    seen: dict[int, list[float]] = {}

    def record(o):
        p, q, v, w = o.position_body, o.q, o.velocity_body, o.angular_velocity_body
        seen[int(o.time_usec)] = [p.x_m, p.y_m, p.z_m, v.x_m_s, v.y_m_s, v.z_m_s, q.w, q.x,
                                  q.y, q.z, w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s]
    try:
        await link.connect(10.0)
        warnings = await link.set_rates(RATE_HZ)
        poller = link.cache._poller
        subscribe_odometry_struct(link._telemetry, record)
        await asyncio.sleep(0.5)
        calls.clear()
        rows = []
        t0 = time.monotonic()
        for _ in range(400):                     # snapshots at ~200 Hz, as a loop takes them
            await asyncio.sleep(1.0 / RATE_HZ)
            s = link.cache.snapshot()
            rows.append((s.posvel_seq, s.state_age_s, s.pos_ned_m.copy(),
                         s.omega_frd_rad_s.copy(), int(poller._last)))
        wall = time.monotonic() - t0
        return (warnings, link.odometry_path, link.cache.state_source, dict(calls), rows,
                seen, wall)
    finally:
        await link.close()


def test_the_default_path_polls_odometry_and_reads_what_the_callback_reads():
    port = free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=free_udp_port()):
        warnings, path, source, calls, rows, seen, wall = asyncio.run(_listen_poll(port))
    assert warnings == [] and path == "poll" and source == "ODOMETRY"
    assert "odometry" not in calls                 # no subscription, no callback per sample
    seqs = [r[0] for r in rows]
    assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False))
    assert (seqs[-1] - seqs[0]) / wall > 100       # a new sample on most snapshots
    assert np.median([r[1] for r in rows]) < 0.01
    matched = 0
    for _, _, pos, omega, ts in rows:
        vals = seen.get(ts)
        if vals is not None:
            matched += 1
            assert pos.tolist() == vals[0:3] and omega.tolist() == vals[10:13]
    assert matched > 200
