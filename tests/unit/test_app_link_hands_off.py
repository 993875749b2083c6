"""After a takeover the link sends nothing that changes the vehicle: every command refuses
with a clear error, setpoints and joint commands are dropped (no MAVSDK needed to check)."""

from __future__ import annotations

import asyncio

import pytest

from uam_offboard.errors import LinkError
from uam_offboard.link import VehicleLink


class _Recorder:
    def __init__(self):
        self.calls = []
        self.destroyed = False

    def __getattr__(self, name):
        def call(*a, **k):
            self.calls.append(name)
        return call

    def destroy(self):
        self.destroyed = True


@pytest.mark.parametrize("command", ["arm", "disarm", "hold", "land", "start_offboard",
                                     "stop_offboard"])
def test_after_hands_off_every_command_refuses_and_nothing_is_sent(command):
    link = VehicleLink("udpin://127.0.0.1:1")
    action, offboard = _Recorder(), _Recorder()
    link._action, link._offboard = action, offboard
    link.hands_off("pilot took over: mode POSCTL")
    assert offboard.destroyed and link.setpoints_blocked
    with pytest.raises(LinkError, match="pilot is in charge"):
        asyncio.run(getattr(link, command)())
    assert not link.send_attitude(1.0, 2.0, 3.0, 0.5)
    assert not link.send_arm((0.1, 0.2))
    assert action.calls == [] and offboard.calls == []
    link._pool.shutdown(wait=False)


def test_takeoff_refuses_too():
    link = VehicleLink("udpin://127.0.0.1:1")
    link._action = _Recorder()
    link.hands_off("kill")
    with pytest.raises(LinkError, match="pilot is in charge"):
        asyncio.run(link.takeoff(2.0))
    assert link._action.calls == []
    link._pool.shutdown(wait=False)
