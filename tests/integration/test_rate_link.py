"""The telemetry the app asks for (issue 14 item 6): the rates it requests and gets from the
simulator, the side channels at their rates reaching the cache, and a vehicle that refuses
the requests (a pymavlink stand-in answering DENIED): the link warns and goes on.

Real MAVSDK (the app's VehicleLink) on loopback; every process and thread started here ends.
"""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.app.options import SIM_SIDE_CHANNELS  # noqa: E402
from uam_offboard.link import VehicleLink  # noqa: E402
from uam_offboard.link.streams import ATTITUDE_EULER_HZ  # noqa: E402
from uam_offboard.sim.endpoint import SIDE_CHANNEL_MAX_HZ  # noqa: E402
from uam_offboard.sim.launch import free_udp_port, run_sim_process  # noqa: E402

pytestmark = pytest.mark.integration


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


def test_the_app_gets_the_rates_it_asks_and_the_side_channels_at_theirs():
    async def run(port):
        # round 3's two-message path (on ODOMETRY: tests/integration/test_link_odometry.py)
        link = VehicleLink(f"udpin://127.0.0.1:{port}", odometry="off")
        link.cache.set_side_channels(SIM_SIDE_CHANNELS)
        calls = _counting(link)
        try:
            await link.connect(10.0)
            warnings = await link.set_rates(200.0)
            await asyncio.sleep(1.0)
            calls.clear()
            truth0 = link.cache.truth_seq
            t0 = time.monotonic()
            await asyncio.sleep(3.0)
            wall = time.monotonic() - t0
            rate = {k: v / wall for k, v in calls.items()}
            return warnings, dict(link.stream_results), rate, \
                (link.cache.truth_seq - truth0) / wall
        finally:
            await link.close()

    port = free_udp_port()
    with run_sim_process(offboard_port=port, gcs_port=free_udp_port()):
        warnings, results, rate, truth_hz = asyncio.run(run(port))
    assert warnings == []
    assert results == {"LOCAL_POSITION_NED": "accepted", "ATTITUDE_QUATERNION": "accepted",
                       "ATTITUDE": "accepted"}
    # (the sim's clock and the host's load: generous bands, the rates are far apart)
    assert 150 < rate["position_velocity_ned"] < 230
    assert 150 < rate["attitude_quaternion"] < 230
    # the body rates: ATTITUDE_QUATERNION's plus ATTITUDE's 5 Hz (main: plus 50 Hz)
    extra = rate["angular_velocity_body"] - rate["attitude_quaternion"]
    assert abs(extra - ATTITUDE_EULER_HZ) < 4.0
    # the arm: one DEBUG_FLOAT_ARRAY per sample at the sim's 50 Hz, no NAMED_VALUE_FLOAT
    assert 40 < rate["debug_float_array"] < 60
    assert "named_value_float" not in rate
    # the truth: five DEBUG_VECT per sample at 10 Hz
    assert 40 < rate["debug_vect"] < 60
    assert abs(truth_hz - SIDE_CHANNEL_MAX_HZ) < 2.5


class RefusingVehicle(threading.Thread):
    """A PX4-looking heartbeat on loopback that answers every COMMAND_LONG with
    ``result`` (DENIED: a vehicle that refuses SET_MESSAGE_INTERVAL)."""

    def __init__(self, client_port: int, result: int):
        super().__init__(daemon=True, name="refusing-vehicle")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.client = ("127.0.0.1", client_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.result = result
        self.stop = threading.Event()
        self.interval_commands = 0

    def _send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.client)
        self.mav.seq = (self.mav.seq + 1) & 0xFF

    def run(self) -> None:
        decoder = mavlink.MAVLink(None)
        next_hb = 0.0
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb = now + 0.5
                    self._send(mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0,
                        mavlink.MAV_STATE_STANDBY, 3))
                try:
                    data, _ = self.sock.recvfrom(65535)
                except (TimeoutError, OSError):
                    continue
                try:
                    msgs = decoder.parse_buffer(data) or []
                except mavlink.MAVError:
                    continue
                for m in msgs:
                    if m.get_type() == "COMMAND_LONG":
                        if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                            self.interval_commands += 1
                        self._send(mavlink.MAVLink_command_ack_message(
                            m.command, self.result, 0, 0, m.get_srcSystem(),
                            m.get_srcComponent()))
        finally:
            self.sock.close()


def test_a_vehicle_that_refuses_the_rates_gives_warnings_not_an_error():
    port = free_udp_port()
    vehicle = RefusingVehicle(port, mavlink.MAV_RESULT_DENIED)

    async def run():
        link = VehicleLink(f"udpin://127.0.0.1:{port}")
        try:
            await link.connect(10.0)
            return await link.set_rates(250.0), dict(link.stream_results)
        finally:
            await link.close()

    vehicle.start()
    try:
        warnings, results = asyncio.run(run())
    finally:
        vehicle.stop.set()
        vehicle.join(5.0)
    assert vehicle.interval_commands >= 3
    assert results == {"ODOMETRY": "DENIED", "LOCAL_POSITION_NED": "DENIED",
                       "ATTITUDE_QUATERNION": "DENIED", "ATTITUDE": "DENIED"}
    assert len(warnings) == 4
    assert warnings[0] == ("telemetry: ODOMETRY at 250 Hz not used (DENIED); flying on "
                           "LOCAL_POSITION_NED + ATTITUDE_QUATERNION at 250 Hz")
    assert warnings[1].startswith("telemetry: LOCAL_POSITION_NED at 250 Hz not set (DENIED)")
    assert all("flying with the vehicle's own rate" in w for w in warnings[1:])
