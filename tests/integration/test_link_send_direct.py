"""``VehicleLink.send_attitude``'s direct C call sends what MAVSDK's public
``Offboard.set_attitude`` sends, real MAVSDK against a pymavlink vehicle on loopback that
records every SET_ATTITUDE_TARGET; a destroyed plugin is refused as the wrapper refuses it.
The vehicle thread ends with the test."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from uam_offboard.link import VehicleLink  # noqa: E402
from uam_offboard.rotations import quat_to_euler_zyx  # noqa: E402
from uam_offboard.sim.launch import free_udp_port  # noqa: E402

pytestmark = pytest.mark.integration


class RecordingVehicle(threading.Thread):
    """A PX4-looking heartbeat source that keeps the SET_ATTITUDE_TARGETs it receives."""

    def __init__(self, client_port: int):
        super().__init__(daemon=True, name="recording-vehicle")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.client = ("127.0.0.1", client_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.stop = threading.Event()
        self.targets: list = []
        self._arrived = threading.Condition()

    def wait_for(self, n: int, timeout_s: float) -> bool:
        """Wait until more than ``n`` SET_ATTITUDE_TARGETs arrived."""
        with self._arrived:
            return self._arrived.wait_for(lambda: len(self.targets) > n, timeout_s)

    def run(self) -> None:
        decoder = mavlink.MAVLink(None)
        next_hb = 0.0
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb = now + 0.2
                    hb = mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0,
                        mavlink.MAV_STATE_STANDBY, 3)
                    self.sock.sendto(hb.pack(self.mav), self.client)
                try:
                    data, _ = self.sock.recvfrom(65535)
                except (TimeoutError, OSError):
                    continue
                try:
                    msgs = decoder.parse_buffer(data) or []
                except mavlink.MAVError:
                    continue
                new = [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
                if new:
                    with self._arrived:
                        self.targets += new
                        self._arrived.notify_all()
        finally:
            self.sock.close()


async def _send(port: int, vehicle: RecordingVehicle, setpoints, *, direct: bool):
    link = VehicleLink(f"udpin://127.0.0.1:{port}")
    try:
        await link.connect(10.0)
        assert link._attitude_direct is not None          # this MAVSDK has the parts used
        if not direct:
            link._attitude_direct = None                  # the public Offboard.set_attitude
        link.allow_setpoints()
        got = []
        for sp in setpoints:
            n = len(vehicle.targets)
            assert link.send_attitude(*sp)
            assert await asyncio.to_thread(vehicle.wait_for, n, 2.0)
            got.append(vehicle.targets[n])
        # the plugin destroyed under the link: refused like the wrapper's _require_handle
        off = link._offboard
        off.destroy()
        with pytest.raises(RuntimeError):
            link.send_attitude(*setpoints[0])
        link._offboard = None                              # (close() must not destroy it twice)
        return got, link.setpoints_sent
    finally:
        await link.close()


SETPOINTS = [(10.0, -5.0, 30.0, 0.6), (-2.5, 4.0, -170.0, 0.31), (0.0, 0.0, 0.0, 1.0)]


def test_the_direct_call_sends_what_the_public_one_sends():
    port = free_udp_port()
    vehicle = RecordingVehicle(port)
    vehicle.start()
    try:
        direct, n_direct = asyncio.run(_send(port, vehicle, SETPOINTS, direct=True))
        public, n_public = asyncio.run(_send(port, vehicle, SETPOINTS, direct=False))
    finally:
        vehicle.stop.set()
        vehicle.join(5.0)
    assert n_direct == n_public == len(SETPOINTS)
    for a, b, (roll, pitch, yaw, thrust) in zip(direct, public, SETPOINTS, strict=True):
        assert (a.type_mask, list(a.q), a.thrust) == (b.type_mask, list(b.q), b.thrust)
        assert a.thrust == pytest.approx(thrust, abs=1e-6)
        eul = quat_to_euler_zyx(list(a.q))
        assert [math.degrees(x) for x in eul] == pytest.approx([roll, pitch, yaw], abs=1e-3)
