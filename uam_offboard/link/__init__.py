"""The MAVSDK adapter: one :class:`VehicleLink` per vehicle (connect with timeouts and clear
messages, health, parameters, commands, offboard attitude setpoints, arm-joint actuators) and
its :class:`TelemetryCache` (latest sample + monotonic receive time of every stream).

MAVSDK's own log goes to Python's ``logging`` (:func:`route_mavsdk_log`). Frames here are
MAVLink's (NED / FRD); the app converts with ``uam_offboard.frames`` only.
"""

from uam_offboard.link.log import MAVSDK_LOGGER, route_mavsdk_log
from uam_offboard.link.telemetry import (
    SideChannels,
    TelemetryCache,
    TelemetrySnapshot,
    TruthSample,
)
from uam_offboard.link.vehicle import (
    ARM_RAD_PER_UNIT,
    DEFAULT_URL,
    VehicleLink,
    arm_rad_to_actuator,
)

__all__ = ["VehicleLink", "TelemetryCache", "TelemetrySnapshot", "TruthSample", "SideChannels",
           "route_mavsdk_log", "MAVSDK_LOGGER", "DEFAULT_URL", "ARM_RAD_PER_UNIT",
           "arm_rad_to_actuator"]
