"""The telemetry the flying app asks the vehicle for, and why (SET_MESSAGE_INTERVAL per
stream, on the app's own link only; docs/flying.md "Telemetry streams").

PX4 starts a companion link in MAVLink mode ``onboard`` (PX4-Autopilot
``src/modules/mavlink/mavlink_main.cpp``, ``streams_mode_onboard``): LOCAL_POSITION_NED 30 Hz,
ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50 Hz, ODOMETRY 30 Hz, DEBUG_VECT /
DEBUG_FLOAT_ARRAY / NAMED_VALUE_FLOAT 10 Hz. The law needs position, velocity, attitude and
body rates at the loop rate; MAVSDK's ``Telemetry`` feeds ``attitude_angular_velocity_body``
from *both* ATTITUDE and ATTITUDE_QUATERNION (each carries the body rates), so at PX4's
defaults the rates callback would run 100 + loop-rate times a second for one set of numbers.
So the app asks (round 4, docs/flying.md "Round 4: ODOMETRY"):

- ODOMETRY at the loop rate when the vehicle streams it in frames the app can use
  (``link/odometry.py``: one sample carries all four; one message and one callback a tick),
  and LOCAL_POSITION_NED and ATTITUDE_QUATERNION at :data:`FALLBACK_HZ`: still subscribed,
  the fallback and the frames' cross-check;
- else (no ODOMETRY, the rate refused, frames it cannot use): LOCAL_POSITION_NED and
  ATTITUDE_QUATERNION at the loop rate (position + velocity; quaternion + body rates:
  everything the law reads), as before round 4, and ODOMETRY back at the vehicle's default;
- ATTITUDE down to :data:`ATTITUDE_EULER_HZ` (nothing in the app reads the Euler angles; its
  body rates duplicate the quaternion message's).

The side channels (arm joints, a simulator's truth) are the sender's: the app asks nothing
for them. A vehicle that refuses a request flies on with its own rate and a warning (the
loop's staleness rules hold whatever the rate).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["StreamRequest", "stream_requests", "odometry_request", "ATTITUDE_EULER_HZ",
           "FALLBACK_HZ", "MSG_LOCAL_POSITION_NED", "MSG_ATTITUDE", "MSG_ATTITUDE_QUATERNION",
           "MSG_ODOMETRY", "TWO_MESSAGES"]

MSG_ATTITUDE = 30                 # MAVLink message ids (common.xml)
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_ODOMETRY = 331
ATTITUDE_EULER_HZ = 5.0           # ATTITUDE: duplicate body rates, Euler angles unused [Hz]
FALLBACK_HZ = 10.0                # LOCAL_POSITION_NED, ATTITUDE_QUATERNION on ODOMETRY [Hz]
TWO_MESSAGES = "LOCAL_POSITION_NED + ATTITUDE_QUATERNION"


@dataclass(frozen=True)
class StreamRequest:
    """One SET_MESSAGE_INTERVAL the app sends: message ``name`` / ``msg_id`` at ``rate_hz``;
    ``why`` says what the app reads from it (and goes into the refusal's warning)."""

    name: str
    msg_id: int
    rate_hz: float
    why: str


def odometry_request(loop_rate_hz: float) -> StreamRequest:
    """The first request: ODOMETRY at the loop rate (then the probe, ``link/odometry.py``)."""
    return StreamRequest("ODOMETRY", MSG_ODOMETRY, float(loop_rate_hz),
                         "position, velocity, attitude and body rates of one sample")


def stream_requests(loop_rate_hz: float, side_channels=None, *,
                    odometry: bool = False) -> list[StreamRequest]:
    """What the app asks for a loop at ``loop_rate_hz`` besides ODOMETRY (see the module
    docstring): ``odometry`` True once the app flies on it."""
    h = float(loop_rate_hz)
    if odometry:
        return [
            StreamRequest("LOCAL_POSITION_NED", MSG_LOCAL_POSITION_NED, min(h, FALLBACK_HZ),
                          "the fallback and the frames' cross-check"),
            StreamRequest("ATTITUDE_QUATERNION", MSG_ATTITUDE_QUATERNION, min(h, FALLBACK_HZ),
                          "the fallback and the frames' cross-check"),
            StreamRequest("ATTITUDE", MSG_ATTITUDE, ATTITUDE_EULER_HZ,
                          "unused; its body rates duplicate ODOMETRY's"),
        ]
    return [
        StreamRequest("LOCAL_POSITION_NED", MSG_LOCAL_POSITION_NED, h,
                      "position and velocity for the law"),
        StreamRequest("ATTITUDE_QUATERNION", MSG_ATTITUDE_QUATERNION, h,
                      "attitude and body rates for the law"),
        StreamRequest("ATTITUDE", MSG_ATTITUDE, ATTITUDE_EULER_HZ,
                      "unused; its body rates duplicate ATTITUDE_QUATERNION's"),
    ]
