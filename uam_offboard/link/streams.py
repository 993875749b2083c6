"""The telemetry the flying app asks the vehicle for, and why (SET_MESSAGE_INTERVAL per
stream, on the app's own link only; docs/flying.md "Telemetry streams").

PX4 starts a companion link in MAVLink mode ``onboard`` (PX4-Autopilot
``src/modules/mavlink/mavlink_main.cpp``, ``streams_mode_onboard``): LOCAL_POSITION_NED 30 Hz,
ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50 Hz, ODOMETRY 30 Hz, DEBUG_VECT /
DEBUG_FLOAT_ARRAY / NAMED_VALUE_FLOAT 10 Hz. The law needs position, velocity, attitude and
body rates at the loop rate; MAVSDK's ``Telemetry`` feeds ``attitude_angular_velocity_body``
from *both* ATTITUDE and ATTITUDE_QUATERNION (each carries the body rates), so at PX4's
defaults the rates callback would run 100 + loop-rate times a second for one set of numbers.
So the app asks:

- LOCAL_POSITION_NED and ATTITUDE_QUATERNION at the loop rate (position + velocity;
  quaternion + body rates: everything the law reads);
- ATTITUDE down to :data:`ATTITUDE_EULER_HZ` (nothing in the app reads the Euler angles; its
  body rates duplicate the quaternion message's).

The side channels (arm joints, a simulator's truth) are the sender's: the app asks nothing
for them. A vehicle that refuses a request flies on with its own rate and a warning (the
loop's staleness rules hold whatever the rate).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["StreamRequest", "stream_requests", "ATTITUDE_EULER_HZ",
           "MSG_LOCAL_POSITION_NED", "MSG_ATTITUDE", "MSG_ATTITUDE_QUATERNION"]

MSG_ATTITUDE = 30                 # MAVLink message ids (common.xml)
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
ATTITUDE_EULER_HZ = 5.0           # ATTITUDE: duplicate body rates, Euler angles unused [Hz]


@dataclass(frozen=True)
class StreamRequest:
    """One SET_MESSAGE_INTERVAL the app sends: message ``name`` / ``msg_id`` at ``rate_hz``;
    ``why`` says what the app reads from it (and goes into the refusal's warning)."""

    name: str
    msg_id: int
    rate_hz: float
    why: str


def stream_requests(loop_rate_hz: float, side_channels=None) -> list[StreamRequest]:
    """What the app asks for a loop at ``loop_rate_hz`` (see the module docstring)."""
    h = float(loop_rate_hz)
    return [
        StreamRequest("LOCAL_POSITION_NED", MSG_LOCAL_POSITION_NED, h,
                      "position and velocity for the law"),
        StreamRequest("ATTITUDE_QUATERNION", MSG_ATTITUDE_QUATERNION, h,
                      "attitude and body rates for the law"),
        StreamRequest("ATTITUDE", MSG_ATTITUDE, ATTITUDE_EULER_HZ,
                      "unused; its body rates duplicate ATTITUDE_QUATERNION's"),
    ]
