"""``VehicleLink.send_attitude``'s direct C call sends what MAVSDK's public
``Offboard.set_attitude`` sends, real MAVSDK against a pymavlink vehicle on loopback (the
odometry tests' vehicle) that records every SET_ATTITUDE_TARGET; a destroyed plugin is
refused as the wrapper refuses it. The vehicle thread ends with the test."""

from __future__ import annotations

import asyncio
import math
import threading

import pytest
from test_link_odometry import NoOdometryVehicle

from uam_offboard.link import VehicleLink
from uam_offboard.rotations import quat_to_euler_zyx
from uam_offboard.sim.launch import free_udp_port

pytestmark = pytest.mark.integration


class RecordingVehicle(NoOdometryVehicle):
    """test_link_odometry's PX4-looking pymavlink vehicle, keeping the SET_ATTITUDE_TARGETs
    it receives."""

    def __init__(self, client_port: int):
        super().__init__(client_port)
        self.targets: list = []
        self._arrived = threading.Condition()

    def wait_for(self, n: int, timeout_s: float) -> bool:
        """Wait until more than ``n`` SET_ATTITUDE_TARGETs arrived."""
        with self._arrived:
            return self._arrived.wait_for(lambda: len(self.targets) > n, timeout_s)

    def on_message(self, m) -> None:
        if m.get_type() == "SET_ATTITUDE_TARGET":
            with self._arrived:
                self.targets.append(m)
                self._arrived.notify_all()
        else:
            super().on_message(m)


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
